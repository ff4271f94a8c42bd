"""The bundled vehicle's emulated autopilot: arming, modes, setpoints, failsafes (pure).

No pymavlink, no sockets, no clocks: the MAVLink face decodes messages into plain values and
passes the simulated time ``t`` (seconds since the vehicle booted) into every call. Every
state change is returned as an :class:`Event` (drained with :meth:`Autopilot.drain_events`);
nothing here logs.

This module is the PX4 flavour and the machinery both flavours share; the ArduCopter flavour
is :class:`sim_bridge.autopilots.ardupilot.ArduCopter`, a subclass that overrides the hooks below
(``_param_specs``, ``_arm_refusal``, ``_fly``, ``_flavour_failsafes`` ...).

PX4 (docs/autopilots.md, "Offboard"): boots in HOLD (AUTO.LOITER). In the air OFFBOARD is
accepted only while a valid setpoint fresher than ``COM_OF_LOSS_T`` exists, else
``MAV_RESULT_TEMPORARILY_REJECTED``; disarmed it is accepted as PX4 v1.17 does (the mode is
selected, arming in it is then refused until setpoints come). Setpoints are received (and
keep the stream alive) in every mode but act only in OFFBOARD. When the stream is older than
``COM_OF_LOSS_T`` in OFFBOARD, PX4's mode fallback runs (:mod:`sim_bridge.autopilots.px4`:
``COM_OBL_RC_ACT``, ``COM_RC_IN_MODE`` and the chain of ``checkModeFallback``; without a
pilot's MANUAL_CONTROL every default ends in AUTO.RTL, flown as that module says), cleared
when the setpoints come back (OFFBOARD again), by a commanded mode, or by disarming. A
refused arming is ``TEMPORARILY_REJECTED`` with PX4's words ("Arming denied: ..."). Auto-disarm
on the ground: ``COM_DISARM_LAND`` after a landing, ``COM_DISARM_PRFLT`` when it never took off;
disarming in the air needs the force magic 21196; arming needs a finite state.

Setpoint checks (a rejected setpoint is counted and never reaches the physics):
non-finite values, quaternion with ``| |q| - 1 | > 1e-3``, a target system/component that is
neither ours nor 0, a type mask that uses neither attitude nor rates (PX4 takes nothing from
it, not even proof of life), SET_ACTUATOR_CONTROL_TARGET group other than 0 or controls
outside -1..1 (thrust outside 0..1).

SET_ACTUATOR_CONTROL_TARGET (group 0: roll, pitch, yaw torque in -1..1 of the vehicle's
per-axis authority, thrust 0..1 through the thrust curve) is the paper's torque loop. PX4
removed the message in v1.14; only this bundled vehicle (and old PX4) takes it, in OFFBOARD.
ArduCopter has no handler for it at all (the ArduCopter flavour ignores it).
"""

from __future__ import annotations

import math
from typing import Literal, Optional

import numpy as np

from offboard.mavlink import modes
from offboard.core.allocation import Mixer, ThrustCurve, allocation_matrix
from offboard.control.px4_loops import AttitudeP, PositionVelocityPID, RatePID, torque_max_nm
from offboard.core.geometry import yaw_of_q
from offboard.core.params import VehicleParams
from sim_bridge.autopilots import px4
from sim_bridge.autopilots.ap_params import (ParamSpec, ParamTable, decode_param_value,  # noqa: F401 (re-exported)
                                   encode_param_value)
from sim_bridge.autopilots.ap_types import (  # noqa: F401 (re-exported)
    ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED, IN_PROGRESS, LANDED_UNDEFINED,
    LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING, IGNORE_ROLL_RATE,
    IGNORE_PITCH_RATE, IGNORE_YAW_RATE, IGNORE_THROTTLE, IGNORE_ATTITUDE, ARM_FORCE_MAGIC,
    GUID_OPTIONS_THRUST, SEVERITY_CRITICAL, SEVERITY_WARNING, SEVERITY_INFO, UNIT_Q_TOL, REJECT_KINDS,
    Event, AttitudeSetpoint, ActuatorSetpoint, Actuation, StateIn)

Flavour = Literal["px4", "ardupilot"]


# =========================================================================================
# The autopilot
# =========================================================================================

class Autopilot:
    """State machine plus the PX4-style controllers it flies with (offboard.control.px4_loops).

    This class is the PX4 flavour; :class:`sim_bridge.autopilots.ardupilot.ArduCopter` overrides the
    hooks (the methods whose docstring says "hook") for ArduCopter."""

    BOOT_MODE = "HOLD"  # mode at power-on
    REBOOT_MODE = "HOLD"  # mode after an in-air restart (sim_bridge.autopilots.vehicle.Fault "reboot")
    # the modes the bundled vehicle flies on request (TERMINATION only as a failsafe)
    MODES: tuple[str, ...] = ("OFFBOARD", "HOLD", "LAND", "POSCTL", "ALTCTL", "STABILIZED", "RTL", "MISSION")
    OFFBOARD_MODES: tuple[str, ...] = ("OFFBOARD",)
    # entering one captures a position to hold (POSCTL, ALTCTL, STABILIZED: centred sticks)
    HOLD_MODES: tuple[str, ...] = ("HOLD", "POSCTL", "ALTCTL", "STABILIZED", "LAND", "RTL")
    UNARMABLE: tuple[str, ...] = ("LAND", "RTL")  # PX4: arming refused in these
    HOVER_PARAM = "MPC_THR_HOVER"

    def __init__(self, flavour: Flavour, vehicle: VehicleParams, gravity_m_s2: float, motors: bool,
                 sysid: int = 1, compid: int = 1):
        if flavour not in ("px4", "ardupilot"):
            raise ValueError(f"unknown autopilot flavour {flavour!r}")
        if flavour == "ardupilot" and type(self) is Autopilot:
            raise ValueError("the ArduPilot flavour is sim_bridge.autopilots.ardupilot.ArduCopter")
        self.flavour: Flavour = flavour
        self.sysid, self.compid = sysid, compid
        self.vehicle = vehicle
        self.g = gravity_m_s2
        self.curve = ThrustCurve.for_vehicle(vehicle, gravity_m_s2)
        self.thrust_max_n = self.curve.thrust_max_n
        hover = self.curve.to_norm(vehicle.mass_kg * gravity_m_s2)
        self.params = ParamTable(self._param_specs(hover))
        self.mixer = Mixer(vehicle) if motors else None
        self.torque_max = torque_max_nm(allocation_matrix(vehicle), vehicle.rotor_speed_min_rad_s,
                                        vehicle.rotor_speed_max_rad_s)
        self.att = AttitudeP()
        self.rate = RatePID(vehicle.inertia_kg_m2, tuple(self.torque_max))
        self.pos = PositionVelocityPID(self.curve.to_newton(hover), self.thrust_max_n, gravity_m_s2)
        self.armed = False
        self.mode = self.BOOT_MODE
        self.counters = {k: 0 for k in REJECT_KINDS}
        self.accepted = 0
        self.events: list[Event] = []
        self.attitude_sp: Optional[AttitudeSetpoint] = None
        self.actuator_sp: Optional[ActuatorSetpoint] = None
        self.last_sp_t: float = -math.inf  # last valid setpoint of any kind
        self.last_thrust_norm: float = hover
        self.hold_sp: Optional[np.ndarray] = None  # position hold / takeoff target
        self.hold_yaw = 0.0
        self.failsafe_since: Optional[float] = None  # in a failsafe hold since
        self.intended_mode = self.BOOT_MODE  # PX4's user intended mode (what was last asked for)
        self.fallback: Optional[px4.Fallback] = None  # PX4's offboard-loss fallback, while it holds
        self.manual_t: Optional[float] = None  # the last MANUAL_CONTROL (PX4: a pilot's input)
        self.home_ned: Optional[np.ndarray] = None  # where it armed (PX4's home)
        self.rtl: Optional[px4.Rtl] = None
        self.landed = True  # the plant touches the ground (the flavour may keep its own flag)
        self.took_off = False
        self.ground_since: Optional[float] = 0.0
        self.armed_at = 0.0
        self._rate_prev: Optional[np.ndarray] = None
        self._ang_acc = np.zeros(3)
        self._sat_pos = np.zeros(3, dtype=bool)
        self._sat_neg = np.zeros(3, dtype=bool)
        # last control targets, for the ATTITUDE_TARGET echo
        self.target_q = np.array([1.0, 0.0, 0.0, 0.0])
        self.target_rate = np.zeros(3)
        self.target_thrust_norm = 0.0
        self.target_mask = 0

    # --- hooks (overridden by sim_bridge.autopilots.ardupilot.ArduCopter) ---------------------------

    def _param_specs(self, hover: float) -> tuple[ParamSpec, ...]:
        """Hook: the parameter table."""
        return px4.px4_params(hover)

    def _stream_timeout_s(self) -> float:
        """Hook: how long a setpoint keeps the offboard stream alive."""
        return self.params["COM_OF_LOSS_T"]

    def _on_fresh(self, t: float) -> None:
        """Hook: a valid setpoint arrived."""

    def _on_mode_change(self, t: float, old: str, new: str, st: Optional[StateIn]) -> None:
        """Hook: the mode changed (after the generic resets)."""

    def _arm_refusal(self, t: float, force: bool, st: StateIn) -> Optional[tuple[int, str]]:
        """Hook: (MAV_RESULT, why) if arming is refused in this state, else None. PX4:
        TEMPORARILY_REJECTED, with the words of its event and the failing check."""
        if force:
            return None
        if self.mode in self.UNARMABLE:
            return TEMPORARILY_REJECTED, "Arming denied: Resolve system health failures first"
        if self.mode == "MISSION":  # the bundled vehicle has no missions
            return TEMPORARILY_REJECTED, "Arming denied: Resolve system health failures first (No valid mission available)"
        if self.mode == "OFFBOARD" and not self.setpoint_fresh(t):
            return TEMPORARILY_REJECTED, "Arming denied: Resolve system health failures first (No offboard signal)"
        if self.mode in px4.NEEDS_MANUAL_CONTROL and not self.has_manual_control(t):
            return TEMPORARILY_REJECTED, "Arming denied: Resolve system health failures first (No manual control input)"
        return None

    DISARM_REFUSED = DENIED  # the MAV_RESULT of a disarm refused in the air (ArduCopter: FAILED)

    def _landed_for_disarm(self) -> bool:
        """Hook: landed, as the disarm check sees it."""
        return self.landed

    def _disarm_refusal(self, force: bool) -> Optional[tuple[int, str]]:
        """(MAV_RESULT, why) if a commanded disarm is refused, else None."""
        if not self._landed_for_disarm() and not force:
            return self.DISARM_REFUSED, "disarming denied: not landed (use force 21196)"
        return None

    def _on_armed(self, t: float, st: StateIn) -> None:
        """Hook: just armed."""

    def _on_disarmed(self, t: float) -> None:
        """Hook: just disarmed."""

    def _on_reboot(self, t: float, st: StateIn) -> None:
        """Hook: an in-air restart."""

    def _mode_refusal(self, t: float, mode: str) -> Optional[tuple[int, str]]:
        """Hook: (MAV_RESULT, why) if switching to ``mode`` is refused now, else None. PX4
        selects any mode while disarmed (arming then checks it); armed, a mode that cannot
        run (OFFBOARD without a fresh setpoint, a pilot mode without manual control) is
        TEMPORARILY_REJECTED."""
        if not self.armed:
            return None
        if mode == "OFFBOARD" and not self.setpoint_fresh(t):
            age = t - self.last_sp_t
            return TEMPORARILY_REJECTED, f"Switching to mode 'Offboard' is currently not possible (no setpoint for {age:.2f} s)"
        if mode in px4.NEEDS_MANUAL_CONTROL and not self.has_manual_control(t):
            return TEMPORARILY_REJECTED, f"Switching to mode '{mode}' is currently not possible (no manual control)"
        if mode == "MISSION":
            return TEMPORARILY_REJECTED, "Switching to mode 'Mission' is currently not possible (no mission)"
        return None

    def _disarmed_tick(self, st: StateIn, dt: float) -> None:
        """Hook: a control tick while disarmed."""

    def _auto_disarm(self, st: StateIn) -> bool:
        """Hook: disarm on the ground when due (True when it did). PX4: COM_DISARM_LAND after a
        landing, COM_DISARM_PRFLT when it never took off; a LAND ends in HOLD."""
        t = st.t_s
        if not (self.landed and self.ground_since is not None):
            return False
        on_ground_for = t - max(self.ground_since, self.armed_at)
        limit = self.params["COM_DISARM_LAND"] if self.took_off else self.params["COM_DISARM_PRFLT"]
        if limit >= 0.0 and on_ground_for >= limit and self.mode != "TAKEOFF":
            self._disarm(t, f"auto-disarm: on the ground for {on_ground_for:.1f} s")
            if self.mode in ("LAND", "RTL"):
                self._set_mode(t, "HOLD", "landed and disarmed", st)
            return True
        return False

    def _flavour_failsafes(self, st: StateIn) -> None:
        """Hook: the flavour's stream-loss failsafe. PX4: the offboard-loss mode fallback
        after COM_OF_LOSS_T (sim_bridge.autopilots.px4), cleared when the setpoints come back."""
        t = st.t_s
        if self.mode == "OFFBOARD" and not self.setpoint_fresh(t):
            age = t - self.last_sp_t
            fb = px4.offboard_loss(int(self.params["COM_OBL_RC_ACT"]), self.has_manual_control(t))
            self._event(t, "failsafe", fb.text, action=fb.mode or "DISARM", chain=list(fb.chain), age_s=age)
            if fb.mode is None:
                self._disarm(t, f"failsafe: offboard setpoint lost for {age:.2f} s (COM_OBL_RC_ACT 7)")
                return
            self._set_mode(t, fb.mode, f"failsafe: offboard setpoint lost for {age:.2f} s > COM_OF_LOSS_T", st)
            self.fallback = fb
            if fb.mode == "TERMINATION":
                self._disarm(t, "failsafe: flight termination (COM_OBL_RC_ACT 6)")
        elif self.fallback is not None and self.intended_mode == "OFFBOARD" and self.setpoint_fresh(t):
            self._set_mode(t, "OFFBOARD", "failsafe cleared: offboard setpoints again", st)
            self.fallback = None

    def _land_speed_m_s(self) -> float:
        """Hook: the final descent speed of LAND."""
        return self.params["MPC_LAND_SPEED"]

    def _fly(self, st: StateIn, dt: float) -> Actuation:
        """Hook: the active control law of an armed vehicle (after the failsafes)."""
        t = st.t_s
        if self.landed:  # PX4 keeps the rate integrators at zero on the ground
            self.rate.reset()
        if self.offboard_mode_active and self.actuator_sp is not None and self.setpoint_fresh(t):
            sp = self.actuator_sp
            torque = sp.torque_norm * self.torque_max
            return self._output(self.curve.to_newton(sp.thrust_norm), torque)
        if self.offboard_mode_active and self.attitude_sp is not None and self.setpoint_fresh(t):
            return self._fly_attitude_sp(st, dt)
        return self._fly_position_mode(st, dt)

    # --- helpers ------------------------------------------------------------------------

    def _event(self, t: float, kind: str, text: str, **data) -> None:
        self.events.append(Event(t, kind, text, data))

    def drain_events(self) -> list[Event]:
        ev, self.events = self.events, []
        return ev

    @property
    def custom_mode(self) -> int:
        return modes.custom_mode_of(self.flavour, self.mode)

    @property
    def offboard_mode_active(self) -> bool:
        return self.mode in self.OFFBOARD_MODES

    def landed_state(self) -> int:
        if self.landed:
            return LANDED_ON_GROUND
        if self.mode == "LAND" or (self.rtl is not None and self.rtl.landing):
            return LANDED_LANDING
        if self.mode == "TAKEOFF":
            return LANDED_TAKEOFF
        return LANDED_IN_AIR

    def _set_mode(self, t: float, mode: str, reason: str, st: Optional[StateIn] = None) -> None:
        if mode == self.mode:
            return
        old, self.mode = self.mode, mode
        self.failsafe_since = None
        if mode in self.HOLD_MODES and st is not None:
            self._capture_hold(st)
        self.rtl = None
        if mode == "RTL" and st is not None:
            self._start_rtl(t, st)
        self.pos.reset()
        self._on_mode_change(t, old, mode, st)
        self._event(t, "mode", f"mode {old} -> {mode}: {reason}", old=old, new=mode, reason=reason)

    def _capture_hold(self, st: StateIn) -> None:
        self.hold_sp = np.array(st.pos_ned_m, dtype=float)
        self.hold_yaw = yaw_of_q(st.q_wxyz)

    def _reject(self, t: float, kind: str, why: str) -> bool:
        self.counters[kind] += 1
        self._event(t, "reject", f"setpoint rejected ({kind}): {why}", reason=kind, count=self.counters[kind])
        return False

    def _target_ok(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.sysid) and target_component in (0, self.compid)

    # --- setpoints ----------------------------------------------------------------------

    def on_attitude_target(self, t: float, target_system: int, target_component: int, type_mask: int,
                           q_wxyz, rates_frd_rad_s, thrust: float) -> bool:
        """SET_ATTITUDE_TARGET (#82). Returns True when accepted."""
        if not self._target_ok(target_system, target_component):
            return self._reject(t, "wrong_target", f"target {target_system}/{target_component}, we are {self.sysid}/{self.compid}")
        use_att = not type_mask & IGNORE_ATTITUDE
        use_rate = (not type_mask & IGNORE_ROLL_RATE, not type_mask & IGNORE_PITCH_RATE, not type_mask & IGNORE_YAW_RATE)
        use_thr = not type_mask & IGNORE_THROTTLE
        if not use_att and not any(use_rate):
            return self._reject(t, "unsupported_mask", f"type_mask {type_mask} ignores attitude and all rates")
        q = np.asarray(q_wxyz, dtype=float)
        w = np.asarray(rates_frd_rad_s, dtype=float)
        used = [thrust] if use_thr else []
        if use_att:
            used += list(q)
        used += [w[i] for i in range(3) if use_rate[i]]
        if not all(math.isfinite(v) for v in used):
            return self._reject(t, "nonfinite", "NaN or Inf in a used field")
        if use_att and abs(float(np.linalg.norm(q)) - 1.0) > UNIT_Q_TOL:
            return self._reject(t, "non_unit_q", f"|q| = {float(np.linalg.norm(q)):.6f}")
        if use_thr and not 0.0 <= thrust <= 1.0:
            # PX4 clips; the bundled vehicle counts it and rejects, so tests see it
            return self._reject(t, "out_of_range", f"thrust {thrust} outside 0..1")
        rates = np.array([w[i] if use_rate[i] else 0.0 for i in range(3)])
        self.attitude_sp = AttitudeSetpoint(t, q / np.linalg.norm(q) if use_att else None, rates, use_rate,
                                            float(thrust) if use_thr else None, int(type_mask))
        self.actuator_sp = None
        self._fresh_stream(t)
        return True

    def on_actuator_target(self, t: float, target_system: int, target_component: int, group: int, controls) -> bool:
        """SET_ACTUATOR_CONTROL_TARGET (#139), group 0 only: controls[0..2] roll/pitch/yaw
        torque -1..1, controls[3] thrust 0..1."""
        if not self._target_ok(target_system, target_component):
            return self._reject(t, "wrong_target", f"target {target_system}/{target_component}, we are {self.sysid}/{self.compid}")
        if group != 0:
            return self._reject(t, "bad_group", f"group_mlx {group} (only 0 is taken)")
        c = [float(v) for v in list(controls)[:4]]
        if not all(math.isfinite(v) for v in c):
            return self._reject(t, "nonfinite", "NaN or Inf in controls[0..3]")
        if not all(-1.0 <= v <= 1.0 for v in c[:3]) or not 0.0 <= c[3] <= 1.0:
            return self._reject(t, "out_of_range", f"controls {c} outside -1..1 / thrust 0..1")
        self.actuator_sp = ActuatorSetpoint(t, np.array(c[:3]), c[3])
        self.attitude_sp = None
        self._fresh_stream(t)
        return True

    def _fresh_stream(self, t: float) -> None:
        self.last_sp_t = t
        self.accepted += 1
        self._on_fresh(t)

    def setpoint_fresh(self, t: float) -> bool:
        return t - self.last_sp_t <= self._stream_timeout_s()

    # --- commands -----------------------------------------------------------------------

    def cmd_arm(self, t: float, arm: bool, force: bool, st: StateIn) -> tuple[int, str]:
        if arm:
            if self.armed:
                return ACCEPTED, "already armed"
            finite = all(math.isfinite(v) for v in (*st.pos_ned_m, *st.vel_ned_m_s, *st.q_wxyz))
            if not finite:
                return DENIED, "arming denied: state estimate not valid"
            refusal = self._arm_refusal(t, force, st)
            if refusal is not None:
                if self.flavour == "px4":  # PX4 says it (STATUSTEXT and EVENT)
                    self._event(t, "text", refusal[1], severity=SEVERITY_CRITICAL)
                return refusal
            self.armed = True
            self.armed_at = t
            self.took_off = not st.on_ground
            self.ground_since = t if st.on_ground else None
            self.rate.reset()
            self.pos.reset()
            self._capture_hold(st)
            self.home_ned = np.array(st.pos_ned_m, dtype=float)
            self._on_armed(t, st)
            self._event(t, "arm", "armed" + (" (forced)" if force else ""), force=force)
            return ACCEPTED, "armed"
        if not self.armed:
            return ACCEPTED, "already disarmed"
        refusal = self._disarm_refusal(force)
        if refusal is not None:
            return refusal
        self._disarm(t, "commanded" + (" (forced)" if force else ""))
        return ACCEPTED, "disarmed"

    def can_arm(self, t: float, st: StateIn) -> bool:
        """Arming would be accepted now (no force)."""
        return self.armed or self._arm_refusal(t, False, st) is None

    def _disarm(self, t: float, reason: str) -> None:
        self.armed = False
        self.rate.reset()
        self.pos.reset()
        self._on_disarmed(t)
        self._event(t, "disarm", f"disarmed: {reason}", reason=reason)
        if self.fallback is not None:  # disarming clears PX4's failsafe: the user's mode again
            self.fallback = None
            if self.mode != "TERMINATION":
                self._set_mode(t, self.intended_mode, "failsafe cleared: disarmed")

    def on_manual_control(self, t: float, target_system: int) -> bool:
        """MANUAL_CONTROL (#69): a pilot's input is there (the sticks themselves are not flown)."""
        if target_system not in (0, self.sysid):
            return False
        self.manual_t = t
        return True

    def has_manual_control(self, t: float) -> bool:
        return px4.manual_control(int(self.params["COM_RC_IN_MODE"]), None if self.manual_t is None
                                  else t - self.manual_t, self.params["COM_RC_LOSS_T"])

    def _start_rtl(self, t: float, st: StateIn) -> None:
        home = self.home_ned if self.home_ned is not None else np.array(st.pos_ned_m, dtype=float)
        self.rtl = px4.Rtl(st.pos_ned_m, home)
        self._event(t, "text", f"RTL: start return at {-st.pos_ned_m[2]:.0f} m "
                               f"({home[2] - st.pos_ned_m[2]:.0f} m above destination)", severity=SEVERITY_INFO)

    def reboot(self, t: float, st: StateIn) -> None:
        """An in-air restart (``sim-vehicle --fault reboot@T``): setpoints forgotten,
        ``REBOOT_MODE`` (HOLD / LOITER) holding the current position, failsafe timers cleared.
        The vehicle stays armed (see ``sim_bridge.autopilots.vehicle.Fault``)."""
        self.attitude_sp = None
        self.actuator_sp = None
        self.last_sp_t = -math.inf
        self.failsafe_since = None
        self.rate.reset()
        self.pos.reset()
        old = self.mode
        self.mode = self.intended_mode = self.REBOOT_MODE
        self.fallback = None
        self._capture_hold(st)
        self._on_reboot(t, st)
        self._event(t, "reboot", "rebooted in the air", old=old)
        if old != self.mode:
            self._event(t, "mode", f"mode {old} -> {self.mode}: reboot", old=old, new=self.mode, reason="reboot")

    def cmd_set_mode(self, t: float, mode: Optional[str], st: StateIn) -> tuple[int, str]:
        """A DO_SET_MODE / SET_MODE request for a canonical mode name (None: not decodable)."""
        if mode is None or mode not in self.MODES:
            return DENIED, f"mode {mode} not supported by the bundled vehicle (have {', '.join(self.MODES)})"
        if mode == self.mode:
            return ACCEPTED, f"already in {mode}"
        refusal = self._mode_refusal(t, mode)
        if refusal is not None:
            return refusal
        self._commanded(t, mode, "commanded", st)
        return ACCEPTED, mode

    def _commanded(self, t: float, mode: str, reason: str, st: Optional[StateIn]) -> None:
        """A mode asked for: the user's intention, and (PX4) the end of a fallback."""
        self.intended_mode = mode
        self.fallback = None
        self._set_mode(t, mode, reason, st)

    def cmd_takeoff(self, t: float, alt_above_home_m: float, st: StateIn) -> tuple[int, str]:
        if not self.armed:
            return DENIED, "takeoff denied: disarmed"
        if not math.isfinite(alt_above_home_m):
            alt_above_home_m = self.params["MIS_TAKEOFF_ALT"]
        self._capture_hold(st)
        self._commanded(t, "TAKEOFF", "commanded takeoff", None)
        self.hold_sp[2] = -abs(alt_above_home_m)
        self._event(t, "command", f"takeoff to {alt_above_home_m:.2f} m", alt=alt_above_home_m)
        return ACCEPTED, "takeoff"

    def cmd_land(self, t: float, st: StateIn) -> tuple[int, str]:
        self._commanded(t, "LAND", "commanded land", st)
        return ACCEPTED, "land"

    def param_set(self, t: float, name: str, value: float) -> tuple[bool, str]:
        ok, why = self.params.set(name, value)
        if ok:
            self._event(t, "param", f"{name} = {self.params[name]}", name=name, value=self.params[name])
            if name == self.HOVER_PARAM:
                self.pos.set_hover_thrust(self.curve.to_newton(self.params[name]))
        return ok, why

    # --- the control step ---------------------------------------------------------------

    def update(self, st: StateIn, dt: float) -> Actuation:
        """One control step at simulated time ``st.t_s``: failsafes, then the active law."""
        self._update_landed(st)
        w = np.asarray(st.rate_frd_rad_s, dtype=float)
        if self._rate_prev is not None and dt > 0.0:  # angular acceleration, 30 Hz low-pass (PX4 IMU_DGYRO_CUTOFF)
            a = 1.0 - math.exp(-2.0 * math.pi * 30.0 * dt)
            self._ang_acc += a * ((w - self._rate_prev) / dt - self._ang_acc)
        self._rate_prev = w.copy()
        if not self.armed:
            self.target_thrust_norm = 0.0
            self._disarmed_tick(st, dt)
            return self._idle()
        self._failsafes(st)
        if not self.armed:
            self._disarmed_tick(st, dt)
            return self._idle()
        return self._fly(st, dt)

    def _update_landed(self, st: StateIn) -> None:
        t = st.t_s
        if st.on_ground and not self.landed:
            self.landed = True
            self.ground_since = t
            self._event(t, "landed", "landed")
        elif not st.on_ground and self.landed:
            self.landed = False
            self.ground_since = None
            if self.armed:
                self.took_off = True
            self._event(t, "landed", "airborne")

    def _failsafes(self, st: StateIn) -> None:
        t = st.t_s
        if self._auto_disarm(st):
            return
        self._flavour_failsafes(st)
        if self.failsafe_since is not None and "SIM_FS_LAND_T" in self.params.specs:  # ArduPilot flavour
            land_t = self.params["SIM_FS_LAND_T"]
            if land_t >= 0.0 and t - self.failsafe_since >= land_t and self.mode != "LAND":
                self._set_mode(t, "LAND", f"failsafe: held {land_t:.1f} s after the loss (SIM_FS_LAND_T)", st)
                self._event(t, "failsafe", "failsafe: held SIM_FS_LAND_T: LAND", action="LAND")

    def _idle(self) -> Actuation:
        if self.mixer is not None:
            return Actuation(0.0, np.zeros(3), np.zeros(4))
        return Actuation(0.0, np.zeros(3), None)

    def _output(self, thrust_n: float, torque: np.ndarray) -> Actuation:
        thrust_n = min(max(float(thrust_n), 0.0), self.thrust_max_n)
        torque = np.clip(np.asarray(torque, dtype=float), -self.torque_max, self.torque_max)
        if self.mixer is None:
            return Actuation(thrust_n, torque, None)
        al = self.mixer.allocate(thrust_n, torque)
        sgn = np.sign(torque)
        self._sat_pos = np.array([al.rp_scaled, al.rp_scaled, al.yaw_scaled]) & (sgn > 0)
        self._sat_neg = np.array([al.rp_scaled, al.rp_scaled, al.yaw_scaled]) & (sgn < 0)
        return Actuation(float(al.wrench[0]), al.wrench[1:].copy(), np.sqrt(al.rotor_speed_sq), al.saturated)

    def _rates_thrust(self, st: StateIn, rate_sp: np.ndarray, thrust_n: float, dt: float) -> Actuation:
        out = self.rate.update(st.rate_frd_rad_s, rate_sp, self._ang_acc, dt, self._sat_pos, self._sat_neg)
        if not out.valid:
            return self._idle()
        self.target_rate = np.asarray(rate_sp, dtype=float)
        self.target_thrust_norm = self.curve.to_norm(thrust_n)
        return self._output(thrust_n, out.torque_frd_nm)

    def _attitude_thrust(self, st: StateIn, q_sp, yaw_rate_ff: float, thrust_n: float, dt: float, mask: int) -> Actuation:
        rate_sp = self.att.update(st.q_wxyz, q_sp, yaw_rate_ff)
        if rate_sp is None:
            return self._idle()
        self.target_q = np.asarray(q_sp, dtype=float)
        self.target_mask = mask
        return self._rates_thrust(st, rate_sp, thrust_n, dt)

    def _climb_thrust(self, st: StateIn, climb_m_s: float, dt: float) -> float:
        return self.pos.climb_rate_thrust(st.vel_ned_m_s[2], -climb_m_s, st.q_wxyz, dt)

    def _fly_attitude_sp(self, st: StateIn, dt: float) -> Actuation:
        sp = self.attitude_sp
        if sp.thrust_norm is not None:
            self.last_thrust_norm = sp.thrust_norm
        F = self.curve.to_newton(self.last_thrust_norm)
        if sp.q_wxyz is None:  # rates + thrust (type_mask 128)
            self.target_mask = sp.type_mask
            return self._rates_thrust(st, sp.rate_frd_rad_s, F, dt)
        # attitude + thrust; a used yaw rate is a feed-forward about world z (PX4)
        yaw_ff = float(sp.rate_frd_rad_s[2]) if sp.use_rate[2] else 0.0
        return self._attitude_thrust(st, sp.q_wxyz, yaw_ff, F, dt, sp.type_mask)

    def _fly_position_mode(self, st: StateIn, dt: float, takeoff: bool = False) -> Actuation:
        if self.hold_sp is None:
            self._capture_hold(st)
        takeoff = takeoff or self.mode == "TAKEOFF"
        if self.landed and not takeoff:
            return self._idle_armed()
        sp = self.hold_sp.copy()
        vel_ff = np.zeros(3)
        if self.mode == "RTL" and self.rtl is not None:
            sp, vel_ff, started = self.rtl.step(st.pos_ned_m, self.params["MPC_XY_CRUISE"], dt)
            if started:
                self._event(st.t_s, "text", "RTL: land at destination", severity=SEVERITY_INFO)
        if self.mode == "LAND" or (self.rtl is not None and self.rtl.landing):
            sp[2] = math.nan
            vel_ff[2] = self._land_speed_m_s()
        if takeoff and abs(st.pos_ned_m[2] - sp[2]) < 0.2:
            if self.mode == "TAKEOFF":
                self._set_mode(st.t_s, "HOLD", "takeoff altitude reached", st)
                self.hold_sp = sp
        out = self.pos.update(st.pos_ned_m, st.vel_ned_m_s, sp, vel_ff, self.hold_yaw, dt)
        if not out.valid:
            return self._idle()
        return self._attitude_thrust(st, out.q_sp_wxyz, 0.0, out.thrust_n, dt, 7)

    def _idle_armed(self) -> Actuation:
        """Armed on the ground in an autopilot mode: rotors at idle, nothing integrates."""
        self.rate.reset()
        self.pos.reset()
        self.target_thrust_norm = 0.0
        return self._idle()

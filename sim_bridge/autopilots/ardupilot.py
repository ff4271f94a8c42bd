"""The bundled vehicle's ArduCopter flavour (pure: no pymavlink, no sockets, no clocks).

:class:`ArduCopter` is :class:`sim_bridge.autopilots.autopilot.Autopilot` with ArduCopter's behaviour
where the offboard program meets it. Each item names the ArduPilot source it follows (read
from ArduPilot master, ``ArduPilot/ardupilot``; the real SITL in ``../shared/sitl`` is
4.7.0-dev); facts and equations are taken, not code.

- Boot in STABILIZE (``ArduCopter/system.cpp`` ``init_ardupilot``: ``set_land_complete(true)``,
  ``set_mode(INITIAL_MODE)``, default 0 = STABILIZE). Without RC the pilot throttle is zero,
  so STABILIZE keeps the rotors at ground idle. The modes flown here: STABILIZE, GUIDED,
  GUIDED_NOGPS, LOITER, LAND.
- Arming (``ArduCopter/AP_Arming_Copter.cpp`` ``arm_checks``): refused unless the mode
  allows it, with the STATUSTEXT ``"Arm: <MODE> mode not armable"`` (``check_failed`` adds
  ``"Arm: "``, severity CRITICAL) and COMMAND_ACK ``MAV_RESULT_FAILED`` (4)
  (``GCS_Common.cpp`` ``handle_command_component_arm_disarm``). A forced arm (21196) skips
  the arm checks (``AP_Arming::arm`` runs only the mandatory ones). A commanded disarm while
  not ``land_complete`` is FAILED unless forced (``AP_Arming_Copter::disarm``).
- SET_ATTITUDE_TARGET exactly as ``ArduCopter/GCS_MAVLink_Copter.cpp``
  ``handle_message_set_attitude_target``: ignored outside GUIDED / GUIDED_NOGPS; throttle
  ignored (bit 64), ``| |q|^2 - 1 | >= 1e-3`` (``Quaternion::is_unit_length``) or body rates
  neither all used nor all ignored (whether the attitude is used or not) re-initialise GUIDED
  (``ModeGuided::init(true)``: velocity-and-acceleration control with zero targets, i.e. a
  position hold; the attitude target is dropped). Thrust is ``constrain(thrust, -1, 1)`` with
  ``GUID_OPTIONS`` bit 3, else a climb rate from ``constrain(thrust, 0, 1)``: 0.5 -> 0, above
  -> ``WPNAV_SPEED_UP``, below -> ``WPNAV_SPEED_DN`` (``constrain_float`` turns NaN into the
  middle of the range). Each kind of refusal is counted (``counters``).
- GUIDED angle control (``ArduCopter/mode_guided.cpp`` ``ModeGuided::angle_control_run``):
  after ``GUID_TIMEOUT`` without a target: level at the target's yaw, zero climb rate (thrust
  mode falls back to climb rate). A positive thrust (or climb rate) sets ``auto_armed``;
  while ``land_complete`` without it: ``make_safe_ground_handling`` (``ArduCopter/mode.cpp``:
  ground idle, rate I terms reset, target level at the current yaw). With it, on the ground:
  ``zero_throttle_and_relax_ac`` and spool up; once the motors reach THROTTLE_UNLIMITED
  ``land_complete`` is cleared, and from then on the controllers run though the ground still
  holds the vehicle. Attitude ignored: ``AC_AttitudeControl::input_rate_bf_roll_pitch_yaw_rads``
  -- the body rates are integrated into the attitude target quaternion (``update_attitude_target``:
  ``q_t <- q_t (x) exp(w_t dt)``) and are the rate loop's feed-forward. Attitude used:
  ``input_quaternion(q, w_body)``: the target is q, the feed-forward ``w_t = R(q) w_body``, and
  the stored q is advanced by ``w_t dt`` each tick (the source passes it by reference).
  ``attitude_controller_run_quat``: rate setpoint = attitude correction (here
  ``offboard.control.px4_loops.AttitudeP`` of target vs measured) + the feed-forward rotated from
  the target frame into the body frame, scaled down between 30 and 60 deg of thrust-vector
  error and dropped (yaw rate = gyro) beyond. Input shaping (``ATC_INPUT_TC``,
  ``ATC_ACCEL_*_MAX``) is not emulated: the target follows the input directly.
- Thrust mode: ``set_throttle_out(thrust, true, ...)`` with the angle boost of
  ``AC_AttitudeControl_Multi::get_throttle_boosted`` (:func:`throttle_boosted`,
  ``ATC_ANGLE_BOOST``, default 1 as in ``AC_AttitudeControl.cpp``).
- Motor spool (``libraries/AP_Motors/AP_MotorsMulticopter.cpp`` ``output_logic``):
  SHUT_DOWN -> GROUND_IDLE -> SPOOLING_UP -> THROTTLE_UNLIMITED -> SPOOLING_DOWN, steps of
  ``dt / MOT_SPOOL_TIME``; ground idle spins at ``MOT_SPIN_ARM / MOT_SPIN_MIN`` of the spin-up
  ratio (defaults 0.5 s, 0.10, 0.15: ``AP_MotorsMulticopter.h``). No thrust below
  SPOOLING_UP; the collective is limited to ``throttle_thrust_max`` while spooling. Armed in
  the air (a bundled-vehicle convenience) the motors count as spooled up and ``auto_armed``
  is set (``Copter::update_auto_armed`` sets it only once the pilot throttle is up).
- The mixer raises the collective for attitude authority only up to ``throttle_avg_max`` =
  ``max(thr, thr (1 - mix) + MOT_THST_HOVER mix)`` (``AC_AttitudeControl_Multi::get_throttle_avg_max``;
  ``mix`` slews between ``ATC_THR_MIX_MIN`` 0.1 and ``_MAX`` 0.5 as ``Copter::update_throttle_thr_mix``
  decides) and scales roll, pitch and yaw down beyond it (``AP_MotorsMatrix::output_armed_stabilizing``),
  so a saturated attitude demand on the ground cannot lift the vehicle.
- Land detector (``ArduCopter/land_detector.cpp`` ``update_land_detector``): disarmed ->
  landed; landed and throttle above half of hover -> not landed; not landed, throttle at its
  lower limit, throttle mix at minimum (no lean target over 15 deg, no angle error over
  30 deg, descent demanded: ``update_throttle_thr_mix``) and resting on the ground (the
  plant's contact stands in for "not accelerating, descent rate low") for
  ``LAND_DETECTOR_TRIGGER_SEC`` = 1 s -> landed. LAND disarms once ``land_complete`` at ground
  idle (``mode_land.cpp``) and stays in LAND; elsewhere ``DISARM_DELAY`` of ``land_complete``
  disarms (``Copter::auto_disarm_check``).
- SET_ACTUATOR_CONTROL_TARGET: ArduCopter has no handler (``GCS_MAVLINK_Copter::handle_message``
  and ``GCS_MAVLINK::handle_message`` have no case for it): ignored, counted as
  ``ignored_actuator``.
- The firmware version (``sim-vehicle --firmware``; 4.0.x has no ``GUID_OPTIONS``, so the
  thrust is always a climb rate) and the telemetry stream groups of REQUEST_DATA_STREAM:
  :mod:`sim_bridge.autopilots.ardupilot_fw`.

Bundled-vehicle additions, not ArduCopter's: ``SIM_FS_LAND_T`` (LAND after the guided
timeout), an in-air reboot fault that comes back in LOITER (the real one reboots into
STABILIZE and would fall), non-finite body rates rejected (``nonfinite``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from offboard.core.geometry import q_conj, q_exp_rate, q_from_euler_rpy, q_mul, q_rotate, q_to_euler_rpy, q_to_rot, yaw_of_q
from offboard.core.params import VehicleParams
from sim_bridge.autopilots.ap_params import ParamSpec
from sim_bridge.autopilots.autopilot import (ACCEPTED, FAILED, GUID_OPTIONS_THRUST, IGNORE_ATTITUDE, IGNORE_PITCH_RATE,
                                  IGNORE_ROLL_RATE, IGNORE_THROTTLE, IGNORE_YAW_RATE, LANDED_IN_AIR,
                                  LANDED_LANDING, LANDED_ON_GROUND, LANDED_TAKEOFF, SEVERITY_CRITICAL, Actuation,
                                  Autopilot, AttitudeSetpoint, StateIn)
from sim_bridge.autopilots.ardupilot_fw import STREAM_GROUPS, Firmware, request_data_stream  # noqa: F401 (re-exported)

# AP_Motors spool states
SHUT_DOWN, GROUND_IDLE, SPOOLING_UP, THROTTLE_UNLIMITED, SPOOLING_DOWN = (
    "SHUT_DOWN", "GROUND_IDLE", "SPOOLING_UP", "THROTTLE_UNLIMITED", "SPOOLING_DOWN")
LAND_DETECTOR_TRIGGER_SEC = 1.0  # ArduCopter/config.h
THRUST_ERROR_ANGLE_RAD = math.radians(30.0)  # AC_ATTITUDE_THRUST_ERROR_ANGLE_RAD
LAND_CHECK_LARGE_ANGLE_RAD = math.radians(15.0)  # land_detector.cpp LAND_CHECK_LARGE_ANGLE_CD
LAND_CHECK_ANGLE_ERROR_RAD = math.radians(30.0)  # land_detector.cpp LAND_CHECK_ANGLE_ERROR_DEG
THR_MIX_MIN, THR_MIX_MAX = 0.1, 0.5  # AC_AttitudeControl_Multi: ATC_THR_MIX_MIN / _MAX defaults
Q_LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def throttle_boosted(throttle: float, q_wxyz, enabled: bool) -> float:
    """``AC_AttitudeControl_Multi::get_throttle_boosted``: ``throttle * inverted * boost`` with
    ``inverted = constrain(10 cos(pitch) cos(roll), 0, 1)`` (1 below 84 deg of tilt, down to 0
    at 90) and ``boost = 1 / constrain(cos(thrust_angle), 0.1, 1)``, the thrust angle being the
    measured body z axis from vertical; unchanged when ``ATC_ANGLE_BOOST`` is 0."""
    if not enabled:
        return float(throttle)
    roll, pitch, _ = q_to_euler_rpy(np.asarray(q_wxyz, dtype=float))
    inverted = min(max(10.0 * math.cos(pitch) * math.cos(roll), 0.0), 1.0)
    cos_thrust_angle = float(q_to_rot(np.asarray(q_wxyz, dtype=float))[2, 2])
    return float(throttle) * inverted / min(max(cos_thrust_angle, 0.1), 1.0)


def _constrain(x: float, lo: float, hi: float) -> float:
    """``constrain_float``: NaN -> the middle of the range."""
    if math.isnan(x):
        return 0.5 * (lo + hi)
    return lo if x < lo else hi if x > hi else x


@dataclass
class _AngleState:
    """``guided_angle_state`` of mode_guided.cpp."""

    update_t: float
    q: Optional[np.ndarray]  # None: attitude ignored (the source's zero quaternion)
    ang_vel_body: np.ndarray
    use_thrust: bool = False
    thrust: float = 0.0  # -1..1, use_thrust
    climb_m_s: float = 0.0  # otherwise


class ArduCopter(Autopilot):
    """ArduCopter's acceptance, GUIDED angle control, land detector and spool (module docstring)."""

    BOOT_MODE = "STABILIZE"
    REBOOT_MODE = "LOITER"  # bundled-vehicle choice: the fault's restart holds (module docstring)
    MODES = ("STABILIZE", "GUIDED", "GUIDED_NOGPS", "LOITER", "LAND")
    OFFBOARD_MODES = ("GUIDED", "GUIDED_NOGPS")
    HOLD_MODES = ("LOITER", "LAND")
    ARMABLE = ("STABILIZE", "GUIDED", "GUIDED_NOGPS", "LOITER")  # Mode::allows_arming (LAND: false)
    HOVER_PARAM = "MOT_THST_HOVER"

    def __init__(self, vehicle: VehicleParams, gravity_m_s2: float, motors: bool, sysid: int = 1, compid: int = 1,
                 firmware: Firmware = Firmware()):
        self.firmware = firmware
        super().__init__("ardupilot", vehicle, gravity_m_s2, motors, sysid, compid)
        self.land_complete = True
        self._land_count_s = 0.0
        self._land_complete_since = 0.0
        self.auto_armed = False
        self.spool = SHUT_DOWN
        self._spool_desired = SHUT_DOWN
        self._spin_up_ratio = 0.0
        self._thrust_max = 0.0  # throttle_thrust_max
        self._throttle_in = 0.0  # this tick's throttle demand 0..1
        self._thrust_in_n = 0.0  # the same in newtons
        self._q_measured = Q_LEVEL.copy()
        self._descent_demanded = False
        self._mix_min = True
        self._rpy_mix = THR_MIX_MIN  # _throttle_rpy_mix
        self.guided_submode = "velaccel"  # ModeGuided::SubMode: velaccel (hold), angle, takeoff
        self.guided_timed_out = False
        self.angle: Optional[_AngleState] = None
        self.ang_vel_target = np.zeros(3)  # AC_AttitudeControl _ang_vel_target_rads

    # --- parameters ----------------------------------------------------------------------

    def _param_specs(self, hover: float) -> tuple[ParamSpec, ...]:
        specs = [ParamSpec("GUID_OPTIONS", 0, "int", 0, 65535, "bits", "bit 3 (8): SET_ATTITUDE_TARGET thrust is thrust")]
        if self.firmware.legacy:  # GUID_OPTIONS arrived in Copter 4.1
            specs = []
        return tuple(specs) + (
            ParamSpec("GUID_TIMEOUT", 3.0, "float", 0.1, 5.0, "s", "guided attitude-target timeout"),
            ParamSpec("DISARM_DELAY", 10.0, "float", 0.0, 127.0, "s", "auto-disarm delay on the ground (0 off)"),
            ParamSpec("MOT_THST_HOVER", hover, "float", 0.125, 0.6875, "norm", "hover thrust"),
            ParamSpec("MOT_SPOOL_TIME", 0.5, "float", 0.05, 2.0, "s", "spool-up time, ground idle to full"),
            ParamSpec("MOT_SPIN_ARM", 0.10, "float", 0.0, 0.2, "norm", "spin when armed (ground idle)"),
            ParamSpec("MOT_SPIN_MIN", 0.15, "float", 0.0, 0.3, "norm", "lowest spin in flight"),
            ParamSpec("ATC_ANGLE_BOOST", 1, "int", 0, 1, "bool", "angle boost of the throttle (1 on)"),
            ParamSpec("WPNAV_SPEED_UP", 250.0, "float", 10.0, 1000.0, "cm/s", "climb rate at thrust 1"),
            ParamSpec("WPNAV_SPEED_DN", 150.0, "float", 10.0, 500.0, "cm/s", "descent rate at thrust 0"),
            ParamSpec("LAND_SPEED", 50.0, "float", 30.0, 200.0, "cm/s", "final descent speed in LAND"),
            ParamSpec("SIM_FS_LAND_T", 10.0, "float", -1.0, 600.0, "s",
                      "bundled vehicle only: time after GUID_TIMEOUT before LAND (<0 never)"),
        )

    def thrust_is_thrust(self) -> bool:
        """``ModeGuided::set_attitude_target_provides_thrust`` (GUID_OPTIONS bit 3; 4.0: never)."""
        return "GUID_OPTIONS" in self.params.specs and bool(int(self.params["GUID_OPTIONS"]) & GUID_OPTIONS_THRUST)

    def _stream_timeout_s(self) -> float:
        return self.params["GUID_TIMEOUT"]

    def _land_speed_m_s(self) -> float:
        return self.params["LAND_SPEED"] / 100.0

    def landed_state(self) -> int:  # GCS_MAVLINK_Copter::landed_state
        if self.land_complete:
            return LANDED_ON_GROUND
        if self.mode == "LAND":
            return LANDED_LANDING
        if self.offboard_mode_active and self.guided_submode == "takeoff":
            return LANDED_TAKEOFF
        return LANDED_IN_AIR

    # --- setpoints ----------------------------------------------------------------------

    def on_attitude_target(self, t: float, target_system: int, target_component: int, type_mask: int,
                           q_wxyz, rates_frd_rad_s, thrust: float) -> bool:
        """``GCS_MAVLINK_Copter::handle_message_set_attitude_target`` (module docstring)."""
        if not self._target_ok(target_system, target_component):
            return self._reject(t, "wrong_target", f"target {target_system}/{target_component}, we are {self.sysid}/{self.compid}")
        if not self.offboard_mode_active:
            return self._reject(t, "not_guided", f"mode {self.mode}: SET_ATTITUDE_TARGET acts in GUIDED only")
        if type_mask & IGNORE_THROTTLE:
            return self._guided_reinit(t, "throttle_ignored", f"type_mask {type_mask}: throttle ignored")
        q = None
        if not type_mask & IGNORE_ATTITUDE:
            q = np.asarray(q_wxyz, dtype=float)
            n2 = float(np.dot(q, q))
            if not abs(n2 - 1.0) < 1e-3:  # NaN fails too
                return self._guided_reinit(t, "non_unit_q", f"|q|^2 = {n2:.6f}")
            q = q / math.sqrt(n2)
        ignored = [bool(type_mask & b) for b in (IGNORE_ROLL_RATE, IGNORE_PITCH_RATE, IGNORE_YAW_RATE)]
        if any(ignored) and not all(ignored):
            return self._guided_reinit(t, "partial_rates", f"type_mask {type_mask}: body rates all three or none")
        w = np.zeros(3) if all(ignored) else np.asarray(rates_frd_rad_s, dtype=float)
        if not np.all(np.isfinite(w)):
            return self._reject(t, "nonfinite", "NaN or Inf in the body rates")
        use_thrust = self.thrust_is_thrust()
        if use_thrust:
            value = _constrain(float(thrust), -1.0, 1.0)
        else:
            thr = _constrain(float(thrust), 0.0, 1.0)
            p = self.params
            value = 0.0 if thr == 0.5 else ((thr - 0.5) * 2.0 * p["WPNAV_SPEED_UP"] if thr > 0.5
                                            else (0.5 - thr) * 2.0 * -p["WPNAV_SPEED_DN"]) / 100.0
        self._set_angle(t, q, w, value, use_thrust)
        self.attitude_sp = AttitudeSetpoint(t, q, w.copy(), (not all(ignored),) * 3, float(thrust), int(type_mask))
        self.actuator_sp = None
        self._fresh_stream(t)
        return True

    def _guided_reinit(self, t: float, kind: str, why: str) -> bool:
        """``copter.mode_guided.init(true)``: velaccel control with zero targets (a hold)."""
        self._reject(t, kind, why + "; guided re-initialised (position hold)")
        self.guided_submode = "velaccel"
        self.attitude_sp = None
        self.hold_sp = None  # captured at the next tick
        self.pos.reset()
        return False

    def _set_angle(self, t: float, q, w: np.ndarray, value: float, use_thrust: bool) -> None:
        """``ModeGuided::set_angle`` (``angle_control_start`` on the first one)."""
        if self.guided_submode != "angle" or self.angle is None:
            self._angle_control_start(t)
        elif not use_thrust and self.angle.use_thrust:
            self.pos.reset()  # thrust -> climb rate: init_U_controller
        a = self.angle
        a.update_t, a.q, a.ang_vel_body, a.use_thrust = t, q, w, use_thrust
        a.thrust, a.climb_m_s = (value, 0.0) if use_thrust else (0.0, value)

    def _angle_control_start(self, t: float) -> None:
        self.guided_submode = "angle"
        self.pos.reset()
        self.angle = _AngleState(t, q_from_euler_rpy(0.0, 0.0, yaw_of_q(self.target_q)), np.zeros(3))

    def on_actuator_target(self, t: float, target_system: int, target_component: int, group: int, controls) -> bool:
        """ArduCopter has no SET_ACTUATOR_CONTROL_TARGET handler: ignored (counted)."""
        return self._reject(t, "ignored_actuator", "ArduCopter has no SET_ACTUATOR_CONTROL_TARGET handler")

    def _on_fresh(self, t: float) -> None:
        # ArduCopter follows targets again as soon as they come back
        if self.guided_timed_out:
            self._event(t, "failsafe", "guided: attitude targets resumed", action="RESUME")
        self.guided_timed_out = False
        self.failsafe_since = None

    # --- commands -----------------------------------------------------------------------

    def _arm_refusal(self, t: float, force: bool, st: StateIn) -> Optional[tuple[int, str]]:
        if not force and self.mode not in self.ARMABLE:
            text = f"Arm: {self.mode} mode not armable"  # AP_Arming_Copter::arm_checks
            self._event(t, "text", text, severity=SEVERITY_CRITICAL)
            return FAILED, text
        return None

    DISARM_REFUSED = FAILED

    def _landed_for_disarm(self) -> bool:
        return self.land_complete  # land_complete (its land detector), not the base's own

    def _on_armed(self, t: float, st: StateIn) -> None:
        self.land_complete = st.on_ground
        self._land_complete_since = t
        self._land_count_s = 0.0
        self.auto_armed = False
        if not st.on_ground:  # armed in the air: take the motors as spooled up, throttle live
            self.spool, self._spin_up_ratio, self._thrust_max = THROTTLE_UNLIMITED, 1.0, 1.0
            self.auto_armed = True

    def _on_disarmed(self, t: float) -> None:
        self._set_land_complete(t, True)
        self.auto_armed = False
        self.spool, self._spin_up_ratio, self._thrust_max = SHUT_DOWN, 0.0, 0.0

    def _on_reboot(self, t: float, st: StateIn) -> None:
        self.guided_submode, self.angle, self.guided_timed_out = "velaccel", None, False

    def _on_mode_change(self, t: float, old: str, new: str, st: Optional[StateIn]) -> None:
        self.guided_timed_out = False
        self.attitude_sp = None
        if new == "GUIDED":  # ModeGuided::init: velaccel_control_start, zero targets
            self.guided_submode, self.angle = "velaccel", None
            if st is None:
                self.hold_sp = None
            else:
                self._capture_hold(st)
        elif new == "GUIDED_NOGPS":  # ModeGuidedNoGPS::init: angle_control_start
            self._angle_control_start(t)

    def cmd_takeoff(self, t: float, alt_above_home_m: float, st: StateIn) -> tuple[int, str]:
        if not self.armed:
            return FAILED, "takeoff denied: disarmed"
        if not self.offboard_mode_active:
            return FAILED, "takeoff denied: ArduCopter takes off in GUIDED"
        if not math.isfinite(alt_above_home_m):
            alt_above_home_m = 2.5
        self._capture_hold(st)
        self.hold_sp[2] = -abs(alt_above_home_m)
        self.guided_submode = "takeoff"
        self._event(t, "command", f"takeoff to {alt_above_home_m:.2f} m", alt=alt_above_home_m)
        return ACCEPTED, "takeoff"

    # --- failsafes ----------------------------------------------------------------------

    def _auto_disarm(self, st: StateIn) -> bool:
        """``Copter::auto_disarm_check``: ``DISARM_DELAY`` of ``land_complete`` (0: off)."""
        delay = self.params["DISARM_DELAY"]
        landed_for = st.t_s - max(self._land_complete_since, self.armed_at)
        if delay > 0.0 and self.land_complete and landed_for >= delay:
            self._disarm(st.t_s, f"auto-disarm: landed for {landed_for:.1f} s")
            return True
        return False

    def _flavour_failsafes(self, st: StateIn) -> None:
        t = st.t_s
        if (self.offboard_mode_active and self.guided_submode == "angle" and not self.guided_timed_out
                and not self.setpoint_fresh(t) and self.last_sp_t > -math.inf):
            self.guided_timed_out = True
            self.failsafe_since = t
            self._event(t, "failsafe", "failsafe: no target > GUID_TIMEOUT: level, 0 climb", action="LEVEL",
                        age_s=t - self.last_sp_t)

    # --- the control step ---------------------------------------------------------------

    def _disarmed_tick(self, st: StateIn, dt: float) -> None:
        self._set_land_complete(st.t_s, True)
        self.spool, self._spin_up_ratio, self._thrust_max = SHUT_DOWN, 0.0, 0.0

    def _fly(self, st: StateIn, dt: float) -> Actuation:
        t = st.t_s
        self._output_logic(dt)  # motors_output runs before the mode (Copter::fast_loop)
        self._spool_desired = THROTTLE_UNLIMITED
        self._throttle_in = self._thrust_in_n = 0.0
        self._q_measured = np.asarray(st.q_wxyz, dtype=float)
        self._descent_demanded = False
        if self.mode == "STABILIZE":  # no RC: pilot throttle zero -> ground idle
            self._descent_demanded = True  # manual throttle at zero: throttle mix minimum
            act = self._idle_armed()
        elif self.mode == "LAND":
            if self.land_complete and self.spool == GROUND_IDLE:  # ModeLand: disarm once landed
                self._disarm(t, "landed (LAND)")
                return self._idle()
            self._descent_demanded = True
            act = self._fly_position_mode(st, dt)
        elif self.mode == "GUIDED_NOGPS" or (self.mode == "GUIDED" and self.guided_submode == "angle"):
            if self.angle is None:
                self._angle_control_start(t)
            act = self._angle_control_run(st, dt)
        elif self.mode == "GUIDED" and self.guided_submode == "takeoff":
            act = self._fly_position_mode(st, dt, takeoff=True)
        elif self.mode == "GUIDED" and self.land_complete:  # velaccel_control_run: is_disarmed_or_landed
            act = self._idle_armed()
        else:  # LOITER, GUIDED velaccel hold
            act = self._fly_position_mode(st, dt)
        self._land_detector(st, dt)
        self._update_throttle_mix(st, dt)
        return act

    def _angle_control_run(self, st: StateIn, dt: float) -> Actuation:
        """``ModeGuided::angle_control_run`` (module docstring)."""
        t = st.t_s
        a = self.angle
        p = self.params
        climb = 0.0
        if not a.use_thrust:
            climb = _constrain(a.climb_m_s, -p["WPNAV_SPEED_DN"] / 100.0, p["WPNAV_SPEED_UP"] / 100.0)
        if t - a.update_t > p["GUID_TIMEOUT"]:
            a.q = q_from_euler_rpy(0.0, 0.0, yaw_of_q(self.target_q))
            a.ang_vel_body = np.zeros(3)
            climb = 0.0
            if a.use_thrust:
                self.pos.reset()
                a.use_thrust = False
        positive = (a.thrust if a.use_thrust else climb) > 0.0
        if positive:
            self.auto_armed = True
        if not self.auto_armed or (self.land_complete and not positive):
            return self._idle_armed()  # make_safe_ground_handling
        if self.land_complete:  # positive on the ground: zero_throttle_and_relax_ac, spool up
            self._relax_target_level(st.q_wxyz)
            if self.spool == THROTTLE_UNLIMITED:
                self._set_land_complete(t, False)
                self.pos.reset()
            self.target_thrust_norm = 0.0
            return self._idle()
        if a.q is None:
            self._update_attitude_target(dt)
            self.ang_vel_target = a.ang_vel_body.copy()
        else:  # input_quaternion: target = q, feed-forward R(q) w_body, q advanced by it
            self.ang_vel_target = q_rotate(a.q, a.ang_vel_body)
            self.target_q = a.q.copy()
            a.q = q_mul(a.q, q_exp_rate(self.ang_vel_target, dt))
            a.q = a.q / np.linalg.norm(a.q)
        rate_sp = self._attitude_controller_run_quat(st)
        if rate_sp is None:
            return self._idle()
        self._descent_demanded = not a.use_thrust and climb < 0.0
        if a.use_thrust:  # set_throttle_out(thrust, apply_angle_boost=true)
            thr = throttle_boosted(a.thrust, st.q_wxyz, bool(p["ATC_ANGLE_BOOST"]))
            F = self.curve.to_newton(min(max(thr, 0.0), 1.0))
        else:
            F = self._climb_thrust(st, climb, dt)
        self.target_mask = 0  # GCS_MAVLINK_Copter::send_attitude_target: "ignore nothing"
        out = self._rates_thrust(st, rate_sp, F, dt)
        self.target_rate = self.ang_vel_target.copy()
        return out

    def _update_attitude_target(self, dt: float) -> None:
        """``AC_AttitudeControl::update_attitude_target``: q_t <- q_t (x) exp(w_t dt)."""
        q = q_mul(self.target_q, q_exp_rate(self.ang_vel_target, dt))
        self.target_q = q / np.linalg.norm(q)

    def _attitude_controller_run_quat(self, st: StateIn) -> Optional[np.ndarray]:
        """Correction (AttitudeP of target vs measured) + feed-forward rotated target -> body."""
        q = np.asarray(st.q_wxyz, dtype=float)
        corr = self.att.update(q, self.target_q, 0.0)
        if corr is None:
            return None
        ff = q_rotate(q_mul(q_conj(q), self.target_q), self.ang_vel_target)
        z_body, z_target = q_to_rot(q)[:, 2], q_to_rot(self.target_q)[:, 2]
        err = math.acos(min(max(float(np.dot(z_body, z_target)), -1.0), 1.0))
        w = np.asarray(st.rate_frd_rad_s, dtype=float)
        if err > 2.0 * THRUST_ERROR_ANGLE_RAD:
            corr[2] = w[2]
        elif err > THRUST_ERROR_ANGLE_RAD:
            k = 1.0 - (err - THRUST_ERROR_ANGLE_RAD) / THRUST_ERROR_ANGLE_RAD
            corr[0] += ff[0] * k
            corr[1] += ff[1] * k
            corr[2] = w[2] * (1.0 - k) + (corr[2] + ff[2]) * k
        else:
            corr = corr + ff
        return corr

    def _relax_target_level(self, q_wxyz) -> None:
        """``input_euler_angle_roll_pitch_euler_rate_yaw_rad(0, 0, 0)`` (no shaping): level."""
        self.target_q = q_from_euler_rpy(0.0, 0.0, yaw_of_q(self.target_q))
        self.ang_vel_target = np.zeros(3)

    def _idle_armed(self) -> Actuation:
        """``Mode::make_safe_ground_handling``: ground idle, rate I terms reset (the source
        relaxes them over 0.16 s), yaw target to the heading at idle, target level."""
        self._spool_desired = GROUND_IDLE
        if self.spool in (SHUT_DOWN, GROUND_IDLE):
            self.target_q = q_from_euler_rpy(0.0, 0.0, yaw_of_q(self._q_measured))
        self._relax_target_level(self.target_q)
        return super()._idle_armed()

    def _output(self, thrust_n: float, torque: np.ndarray) -> Actuation:
        """The motors: no output below SPOOLING_UP, collective capped while spooling, and the
        mixer may raise the collective for attitude control only up to ``throttle_avg_max``
        (``AP_MotorsMatrix::output_armed_stabilizing`` scales roll, pitch and yaw down instead:
        ``rpy_scale <= -throttle_avg_max / rpy_low``, limit flags set)."""
        self._thrust_in_n = max(float(thrust_n), 0.0)
        self._throttle_in = self.curve.to_norm(self._thrust_in_n)
        if self.spool in (SHUT_DOWN, GROUND_IDLE):
            return self._idle()
        if self.spool in (SPOOLING_UP, SPOOLING_DOWN):
            thrust_n = min(float(thrust_n), self.curve.to_newton(self._thrust_max))
        act = super()._output(thrust_n, torque)
        cap = max(float(thrust_n), self.curve.to_newton(self._throttle_avg_max()))
        if self.mixer is None or act.thrust_n <= cap + 1e-6:
            return act
        torque = np.asarray(torque, dtype=float)
        k_lo, k_hi = 0.0, 1.0
        for _ in range(20):  # the largest common scale of the torques that keeps the collective down
            k = 0.5 * (k_lo + k_hi)
            if super()._output(thrust_n, torque * k).thrust_n > cap + 1e-6:
                k_hi = k
            else:
                k_lo = k
        act = super()._output(thrust_n, torque * k_lo)
        self._sat_pos, self._sat_neg = torque > 0.0, torque < 0.0  # limit.roll/pitch/yaw: no I growth
        return act

    def _throttle_avg_max(self) -> float:
        """``AC_AttitudeControl_Multi::get_throttle_avg_max``: max(thr, thr (1 - mix) + hover mix)."""
        thr = min(max(self._throttle_in, 0.0), 1.0)
        return max(thr, thr * (1.0 - self._rpy_mix) + self.params["MOT_THST_HOVER"] * self._rpy_mix)

    def _update_throttle_mix(self, st: StateIn, dt: float) -> None:
        """``Copter::update_throttle_thr_mix`` (ATC_THR_MIX_MIN 0.1 / _MAX 0.5) and the slew of
        ``update_throttle_rpy_mix`` (up 2 /s, down 0.5 /s)."""
        tilt = math.acos(min(max(float(q_to_rot(self.target_q)[2, 2]), -1.0), 1.0))
        err = math.acos(min(max(float(np.dot(q_to_rot(self.target_q)[:, 2], q_to_rot(st.q_wxyz)[:, 2])), -1.0), 1.0))
        self._mix_min = self.land_complete or (self._descent_demanded and tilt <= LAND_CHECK_LARGE_ANGLE_RAD
                                               and err <= LAND_CHECK_ANGLE_ERROR_RAD)
        want = THR_MIX_MIN if self._mix_min else THR_MIX_MAX
        if self._rpy_mix < want:
            self._rpy_mix = min(self._rpy_mix + 2.0 * dt, want)
        else:
            self._rpy_mix = max(self._rpy_mix - 0.5 * dt, want)

    def _output_logic(self, dt: float) -> None:
        """``AP_MotorsMulticopter::output_logic`` with the last tick's desired state and throttle."""
        step = dt / max(self.params["MOT_SPOOL_TIME"], 0.05)
        want = self._spool_desired
        s = self.spool
        if s == SHUT_DOWN:
            self._spin_up_ratio, self._thrust_max = 0.0, 0.0
            if want != SHUT_DOWN:
                self.spool = GROUND_IDLE
        elif s == GROUND_IDLE:
            if want == SHUT_DOWN:
                self._spin_up_ratio -= step
                if self._spin_up_ratio <= 0.0:
                    self._spin_up_ratio, self.spool = 0.0, SHUT_DOWN
            elif want == THROTTLE_UNLIMITED:
                self._spin_up_ratio += step
                if self._spin_up_ratio >= 1.0:
                    self._spin_up_ratio, self.spool = 1.0, SPOOLING_UP
            else:
                spin_min = self.params["MOT_SPIN_MIN"]
                arm_ratio = self.params["MOT_SPIN_ARM"] / spin_min if spin_min > 0.0 else 0.0
                self._spin_up_ratio += min(max(arm_ratio - self._spin_up_ratio, -step), step)
            self._thrust_max = 0.0
        elif s == SPOOLING_UP:
            if want != THROTTLE_UNLIMITED:
                self.spool = SPOOLING_DOWN
                return
            self._thrust_max += step
            if self._thrust_max >= min(self._throttle_in, 1.0):
                self._thrust_max, self.spool = 1.0, THROTTLE_UNLIMITED
        elif s == THROTTLE_UNLIMITED:
            self._thrust_max = 1.0
            if want != THROTTLE_UNLIMITED:
                self.spool = SPOOLING_DOWN
        else:  # SPOOLING_DOWN
            if want == THROTTLE_UNLIMITED:
                self.spool = SPOOLING_UP
                return
            self._thrust_max = max(self._thrust_max - step, 0.0)
            if self._thrust_max == 0.0:
                self.spool = GROUND_IDLE

    def _set_land_complete(self, t: float, value: bool) -> None:
        if self.land_complete == value:
            return
        self.land_complete = value
        self._land_count_s = 0.0
        if value:
            self._land_complete_since = t
        self._event(t, "land_complete", "land complete" if value else "not landed", value=value)

    def _land_detector(self, st: StateIn, dt: float) -> None:
        """``Copter::update_land_detector`` (module docstring) after this tick's law."""
        t = st.t_s
        if self.land_complete:
            if self._throttle_in > 0.5 * self.params["MOT_THST_HOVER"]:
                self._set_land_complete(t, False)
            return
        lower_limit = self._thrust_in_n <= self.pos.gains.thrust_min_norm * self.thrust_max_n + 1e-6
        if lower_limit and self._mix_min and st.on_ground:
            self._land_count_s += dt
            if self._land_count_s >= LAND_DETECTOR_TRIGGER_SEC:
                self._set_land_complete(t, True)
        else:
            self._land_count_s = 0.0

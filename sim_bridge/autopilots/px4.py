"""The bundled PX4 flavour's parameters, its offboard-loss failsafe and its RTL (pure: no I/O).

Offboard loss. Read from PX4 (``PX4/PX4-Autopilot``, ``src/modules/commander/failsafe/failsafe.cpp``;
facts taken, not code) and checked against the PX4 v1.17 SITL of ``../shared/sitl/px4``:

- The offboard signal is lost when no setpoint came for ``COM_OF_LOSS_T`` (1 s). In a mode
  that needs it (OFFBOARD), ``Failsafe::checkModeFallback`` picks the action of
  ``COM_OBL_RC_ACT`` (``fromOffboardLossActParam``): 0 Position mode (the default, also for
  any unknown value), 1 Altitude mode, 2 Stabilized, 3 Return, 4 Land, 5 Hold, 6 Terminate,
  7 Disarm. Disarm ends there; every other action names the mode the vehicle should fly.
- Then the chain: Position mode that cannot run falls back to Altitude mode, Altitude mode
  to Stabilized (``COM_POSCTL_NAVL`` 0, the Altitude/Manual branch; this PX4 build has no
  such parameter and behaves so), and last, a mode that cannot run becomes Return (RTL).
- Position, Altitude and Stabilized need manual control (a pilot's sticks). Manual control
  comes from RC or from MAVLink MANUAL_CONTROL as ``COM_RC_IN_MODE`` says: 0 RC only, 1
  MAVLink only, 2 and 3 either, 4 none, 5..8 either by priority. The bundled vehicle has
  no RC; MAVLink manual control counts while a MANUAL_CONTROL came within ``COM_RC_LOSS_T``.
  Hold, Land and Return need a position estimate and a home, which the bundled vehicle always
  has: so without a pilot, 0..2 all end in RTL (the real SITL: "Failsafe activated:
  switching to RTL" 1.04 s after the last setpoint, HEARTBEAT AUTO.RTL at 1.78 s).
- The fallback is cleared when its condition clears (the default ``ClearCondition``): when
  setpoints come again PX4 goes back to OFFBOARD; a commanded mode (a user takeover, always
  allowed for the mode fallback) or disarming clears it too, and once disarmed the vehicle
  shows the user's mode again (the SITL showed OFFBOARD after RTL had landed and disarmed).

The texts are PX4's event texts ("Failsafe activated: switching to RTL"), which the bundled
vehicle sends as STATUSTEXT (it sends no EVENT).

RTL (AUTO.RTL), kept simple: home is where the vehicle armed; it flies back to home's
horizontal position at the altitude it had when RTL began (no climb to ``RTL_RETURN_ALT``,
no ``RTL_CONE_ANG`` cone, no ``RTL_LAND_DELAY`` loiter, no rally points), along a
setpoint that moves at ``MPC_XY_CRUISE``, then lands there as LAND does (``MPC_LAND_SPEED``)
and disarms after ``COM_DISARM_LAND``. Near home, as in every test here, that is what the
real SITL did too: "RTL: start return at 493 m (1 m above destination)", "RTL: land at
destination". Its texts go out as STATUSTEXT. The flight modes the fallback can choose
besides (POSCTL, ALTCTL, STABILIZED: only with a pilot's MANUAL_CONTROL, whose sticks the
bundled vehicle does not read) are flown as a position hold; TERMINATION cuts the motors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from sim_bridge.autopilots.ap_params import ParamSpec

# COM_OBL_RC_ACT -> (failsafe_action_t description, the mode the vehicle should fly; None: disarm)
OBL_ACTIONS: dict[int, tuple[str, Optional[str]]] = {
    0: ("Position mode", "POSCTL"),
    1: ("Altitude mode", "ALTCTL"),
    2: ("Stabilized mode", "STABILIZED"),
    3: ("RTL", "RTL"),
    4: ("Land", "LAND"),
    5: ("Hold", "HOLD"),
    6: ("terminate", "TERMINATION"),
    7: ("disarm", None),
}
ACTION_OF_MODE = {m: a for a, m in OBL_ACTIONS.values() if m is not None}
NEEDS_MANUAL_CONTROL = ("POSCTL", "ALTCTL", "STABILIZED")  # mode_req_manual_control
RC_IN_MODES_WITH_MAVLINK = (1, 2, 3, 5, 6, 7, 8)  # COM_RC_IN_MODE values that take MANUAL_CONTROL


def px4_params(hover: float) -> tuple[ParamSpec, ...]:
    """The PX4 flavour's parameters (PX4's names, defaults and ranges; COM_RC_IN_MODE as
    the real SITL has it, 1: MAVLink only)."""
    return (
        ParamSpec("COM_OF_LOSS_T", 1.0, "float", 0.0, 60.0, "s", "offboard setpoint freshness / loss time"),
        ParamSpec("COM_OBL_RC_ACT", 0, "int", 0, 7, "enum",
                  "offboard loss: 0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
        ParamSpec("COM_RC_IN_MODE", 1, "int", 0, 8, "enum",
                  "manual control from 0 RC, 1 MAVLink, 2/3 either, 4 none, 5..8 by priority"),
        ParamSpec("COM_RC_LOSS_T", 0.5, "float", 0.0, 35.0, "s", "manual control loss time"),
        ParamSpec("COM_DISARM_LAND", 2.0, "float", -1.0, 20.0, "s", "auto-disarm after landing (<0 off)"),
        ParamSpec("COM_DISARM_PRFLT", 10.0, "float", -1.0, 60.0, "s", "auto-disarm if no takeoff (<0 off)"),
        ParamSpec("MPC_THR_HOVER", hover, "float", 0.1, 0.8, "norm", "hover thrust of the own position loop"),
        ParamSpec("MPC_LAND_SPEED", 0.7, "float", 0.1, 5.0, "m/s", "descent speed in LAND"),
        ParamSpec("MPC_XY_CRUISE", 5.0, "float", 3.0, 20.0, "m/s", "horizontal speed of RTL's return"),
        ParamSpec("MIS_TAKEOFF_ALT", 2.5, "float", 0.0, 100.0, "m", "default takeoff altitude"),
    )


# HEARTBEAT.base_mode flags besides CUSTOM_MODE_ENABLED and SAFETY_ARMED, per mode
# (PX4 mavlink_messages.cpp get_mavlink_navigation_mode; a multicopter)
_MANUAL_INPUT, _STABILIZE, _GUIDED, _AUTO = 64, 16, 8, 4  # MAV_MODE_FLAG
BASE_MODE_FLAGS: dict[str, int] = {
    "MANUAL": _MANUAL_INPUT | _STABILIZE, "ACRO": _MANUAL_INPUT, "RATTITUDE": _MANUAL_INPUT,
    "STABILIZED": _MANUAL_INPUT | _STABILIZE, "ALTCTL": _MANUAL_INPUT | _STABILIZE,
    "POSCTL": _MANUAL_INPUT | _STABILIZE, "ORBIT": _MANUAL_INPUT | _STABILIZE,  # v1.17: not GUIDED (81 seen)
    "TERMINATION": _MANUAL_INPUT,
}  # every AUTO mode and OFFBOARD: AUTO | STABILIZE | GUIDED (29 seen in HOLD, RTL, LAND, MISSION)


def base_mode_flags(mode: str) -> int:
    return BASE_MODE_FLAGS.get(mode, _AUTO | _STABILIZE | _GUIDED)


@dataclass(frozen=True)
class Fallback:
    mode: Optional[str]  # the mode to fly; None: disarm
    action: str  # failsafe_action_t description, as PX4's event text says it
    chain: tuple[str, ...]  # the modes tried, in order

    @property
    def text(self) -> str:
        return f"Failsafe activated: switching to {self.action}"


def manual_control(rc_in_mode: int, mavlink_age_s: Optional[float], rc_loss_t_s: float) -> bool:
    """A pilot's input is there: MAVLink MANUAL_CONTROL accepted by ``COM_RC_IN_MODE`` and
    fresher than ``COM_RC_LOSS_T`` (the bundled vehicle has no RC receiver)."""
    return (int(rc_in_mode) in RC_IN_MODES_WITH_MAVLINK and mavlink_age_s is not None
            and mavlink_age_s <= rc_loss_t_s)


def can_run(mode: str, has_manual_control: bool) -> bool:
    return has_manual_control or mode not in NEEDS_MANUAL_CONTROL


def offboard_loss(obl_rc_act: int, has_manual_control: bool) -> Fallback:
    """What PX4 does when the offboard signal is lost in OFFBOARD (the module docstring)."""
    action, mode = OBL_ACTIONS.get(int(obl_rc_act), OBL_ACTIONS[0])
    if mode is None:
        return Fallback(None, action, ("disarm",))
    chain = [mode]
    if mode == "POSCTL" and not can_run(mode, has_manual_control):
        mode = "ALTCTL"
        chain.append(mode)
    if mode == "ALTCTL" and not can_run(mode, has_manual_control):
        mode = "STABILIZED"
        chain.append(mode)
    if not can_run(mode, has_manual_control):
        mode = "RTL"
        chain.append(mode)
    return Fallback(mode, ACTION_OF_MODE.get(mode, action), tuple(chain))


class Rtl:
    """AUTO.RTL's path (the module docstring): a setpoint moving to home at the entry
    altitude at ``cruise_m_s``, then a descent at home."""

    ARRIVED_M = 0.5  # horizontally this close to home (and the setpoint there): land

    def __init__(self, pos_ned_m, home_ned_m) -> None:
        self.home = np.array(home_ned_m, dtype=float)
        self.sp = np.array(pos_ned_m, dtype=float)  # the moving setpoint, at the entry altitude
        self.landing = False

    def step(self, pos_ned_m, cruise_m_s: float, dt: float) -> tuple[np.ndarray, np.ndarray, bool]:
        """(position setpoint (z NaN: descend), velocity feed-forward, just started landing)."""
        d = self.home[:2] - self.sp[:2]
        dist = float(np.hypot(*d))
        vel = np.zeros(3)
        if dist > 1e-9:
            step = min(cruise_m_s * dt, dist)
            self.sp[:2] += d / dist * step
            if step < dist:
                vel[:2] = d / dist * cruise_m_s
        started = False
        if not self.landing and dist <= 1e-9 and math.hypot(*(np.asarray(pos_ned_m[:2]) - self.home[:2])) <= self.ARRIVED_M:
            self.landing = started = True
        if self.landing:
            sp = np.array([self.home[0], self.home[1], math.nan])
            return sp, vel, started
        return self.sp.copy(), vel, started


__all__ = ["Fallback", "OBL_ACTIONS", "Rtl", "manual_control", "can_run", "offboard_loss", "px4_params"]

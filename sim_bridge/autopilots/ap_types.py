"""The values the bundled vehicle's autopilot takes and returns, and the MAVLink constants it
uses (pure; re-exported by :mod:`sim_bridge.autopilots.autopilot`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

# MAV_RESULT (common.xml)
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED, IN_PROGRESS = 0, 1, 2, 3, 4, 5
# MAV_LANDED_STATE (common.xml)
LANDED_UNDEFINED, LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 0, 1, 2, 3, 4
# ATTITUDE_TARGET_TYPEMASK bits (common.xml)
IGNORE_ROLL_RATE, IGNORE_PITCH_RATE, IGNORE_YAW_RATE = 1, 2, 4
IGNORE_THROTTLE, IGNORE_ATTITUDE = 64, 128
ARM_FORCE_MAGIC = 21196
GUID_OPTIONS_THRUST = 8  # ArduCopter GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET thrust is thrust

# MAV_SEVERITY (common.xml)
SEVERITY_CRITICAL, SEVERITY_WARNING, SEVERITY_INFO = 2, 4, 6

UNIT_Q_TOL = 1e-3
# Setpoint counters. The last three are ArduCopter's: a SET_ATTITUDE_TARGET outside GUIDED,
# one with the throttle ignored (GUIDED re-initialised), a SET_ACTUATOR_CONTROL_TARGET.
REJECT_KINDS = ("nonfinite", "non_unit_q", "wrong_target", "unsupported_mask", "partial_rates",
                "bad_group", "out_of_range", "not_guided", "throttle_ignored", "ignored_actuator")


@dataclass(frozen=True)
class Event:
    t_s: float
    kind: str  # mode, arm, disarm, failsafe, reject, command, param, landed, text (a STATUSTEXT), land_complete
    text: str
    data: dict = field(default_factory=dict)


@dataclass(frozen=True)
class AttitudeSetpoint:
    t_s: float
    q_wxyz: Optional[np.ndarray]  # None: attitude ignored
    rate_frd_rad_s: np.ndarray  # ignored components are 0 (use_rate says which)
    use_rate: tuple[bool, bool, bool]
    thrust_norm: Optional[float]  # None: throttle ignored (the last one is kept)
    type_mask: int


@dataclass(frozen=True)
class ActuatorSetpoint:
    t_s: float
    torque_norm: np.ndarray  # -1..1
    thrust_norm: float  # 0..1


@dataclass(frozen=True)
class Actuation:
    """What goes into the plant: (F, tau) and, with motors, the rotor speed commands."""

    thrust_n: float
    torque_frd_nm: np.ndarray
    rotor_cmd_rad_s: Optional[np.ndarray]
    saturated: bool = False


@dataclass(frozen=True)
class StateIn:
    """Ground truth the autopilot reads (its 'estimator' is perfect)."""

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    q_wxyz: np.ndarray
    rate_frd_rad_s: np.ndarray
    on_ground: bool

"""Flight-mode tables of the two autopilot flavours (pure: no pymavlink, no I/O).

Shared by the controller's link and by the bundled vehicle, so that both sides agree on
what a HEARTBEAT ``custom_mode`` means and on what ``MAV_CMD_DO_SET_MODE`` carries
(docs/autopilots.md, "Vehicle identity and modes").

PX4: ``custom_mode = main << 16 | sub << 24`` (``px4_custom_mode.h``); the sub mode only
means something for AUTO (and POSCTL's ORBIT).  ArduCopter: ``custom_mode`` is the mode
number itself (``ArduCopter/mode.h``).

Names are upper-case strings.  Each mode has one canonical name (what :func:`mode_name`
returns); :func:`custom_mode_of` also accepts a few aliases (``AUTO.LOITER`` for PX4's
``HOLD``, ``POSITION`` for ``POSCTL`` ...), case-insensitively.
"""

from __future__ import annotations

from typing import Literal, Optional

Flavour = Literal["px4", "ardupilot"]
FLAVOURS: tuple[Flavour, ...] = ("px4", "ardupilot")

# MAV_AUTOPILOT values of HEARTBEAT.autopilot (common.xml).
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12

# MAV_MODE_FLAG bits of HEARTBEAT.base_mode and DO_SET_MODE param1 (common.xml).
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128


class ModeError(ValueError):
    """An unknown flavour or mode name (one-line message listing what is accepted)."""


# --- PX4 ---------------------------------------------------------------------------------

PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7
PX4_MAIN_RATTITUDE = 8
PX4_MAIN_TERMINATION = 10

# canonical name -> (main, sub)
_PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (PX4_MAIN_MANUAL, 0),
    "ALTCTL": (PX4_MAIN_ALTCTL, 0),
    "POSCTL": (PX4_MAIN_POSCTL, 0),
    "ORBIT": (PX4_MAIN_POSCTL, 1),
    "READY": (PX4_MAIN_AUTO, 1),
    "TAKEOFF": (PX4_MAIN_AUTO, 2),
    "HOLD": (PX4_MAIN_AUTO, 3),
    "MISSION": (PX4_MAIN_AUTO, 4),
    "RTL": (PX4_MAIN_AUTO, 5),
    "LAND": (PX4_MAIN_AUTO, 6),
    "FOLLOW_TARGET": (PX4_MAIN_AUTO, 8),
    "PRECLAND": (PX4_MAIN_AUTO, 9),
    "VTOL_TAKEOFF": (PX4_MAIN_AUTO, 10),
    "ACRO": (PX4_MAIN_ACRO, 0),
    "OFFBOARD": (PX4_MAIN_OFFBOARD, 0),
    "STABILIZED": (PX4_MAIN_STABILIZED, 0),
    "RATTITUDE": (PX4_MAIN_RATTITUDE, 0),
    "TERMINATION": (PX4_MAIN_TERMINATION, 0),
}
_PX4_ALIASES: dict[str, str] = {
    "POSITION": "POSCTL",
    "ALTITUDE": "ALTCTL",
    "POSCTL.ORBIT": "ORBIT",
    "AUTO.READY": "READY",
    "AUTO.TAKEOFF": "TAKEOFF",
    "AUTO.LOITER": "HOLD",
    "LOITER": "HOLD",
    "AUTO.MISSION": "MISSION",
    "AUTO.RTL": "RTL",
    "AUTO.LAND": "LAND",
    "AUTO.FOLLOW_TARGET": "FOLLOW_TARGET",
    "AUTO.PRECLAND": "PRECLAND",
    "AUTO.VTOL_TAKEOFF": "VTOL_TAKEOFF",
    # MAVSDK's FlightMode names (offboard.flight.mavsdk_flight reports them as they are)
    "RETURN_TO_LAUNCH": "RTL",
    "RETURN": "RTL",
    "FOLLOW_ME": "FOLLOW_TARGET",
}
_PX4_BY_MAIN_SUB = {v: k for k, v in _PX4_MODES.items()}

# --- ArduCopter ----------------------------------------------------------------------------

_APM_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "FLIP": 14,
    "AUTOTUNE": 15,
    "POSHOLD": 16,
    "BRAKE": 17,
    "THROW": 18,
    "AVOID_ADSB": 19,
    "GUIDED_NOGPS": 20,
    "SMART_RTL": 21,
    "FLOWHOLD": 22,
    "FOLLOW": 23,
    "ZIGZAG": 24,
    "SYSTEMID": 25,
    "AUTOROTATE": 26,
    "AUTO_RTL": 27,
    "TURTLE": 28,
}
_APM_ALIASES: dict[str, str] = {"ALTHOLD": "ALT_HOLD", "HOLD": "LOITER"}
_APM_BY_NUMBER = {v: k for k, v in _APM_MODES.items()}

# The three modes the offboard program itself switches to.
_OFFBOARD = {"px4": "OFFBOARD", "ardupilot": "GUIDED"}
# ArduCopter without GPS could use BRAKE; LOITER is chosen (it needs a position estimate,
# which the offboard position loop needs anyway).
_HOLD = {"px4": "HOLD", "ardupilot": "LOITER"}
_LAND = {"px4": "LAND", "ardupilot": "LAND"}


# Modes in which the autopilot itself brings the vehicle to safety: where its own failsafes
# send it (PX4: COM_OBL_RC_ACT, NAV_DLL_ACT, NAV_RCL_ACT, COM_LOW_BAT_ACT ... and the
# fallback chain of failsafe.cpp checkModeFallback, which ends in RTL; ArduCopter: FS_GCS_ENABLE,
# FS_THR_ENABLE, BATT_FS_*, FS_EKF_ACTION ...), plus the HOLD and LAND modes the offboard
# program's own failsafe asks for. A flight whose vehicle is in one of them has ended safely:
# the controller commands nothing over it (offboard.flight.mission, ``mission.autopilot_failsafe``),
# and offboard.lab.faults counts it as an allowed end state. Pilot modes (PX4 POSCTL, ALTCTL,
# STABILIZED ..., ArduCopter STABILIZE, ALT_HOLD, POSHOLD ...) are not in the set: they are
# safe only with a pilot on the sticks.
_SAFE_END: dict[str, tuple[str, ...]] = {
    "px4": ("HOLD", "LAND", "RTL", "PRECLAND"),
    "ardupilot": ("LOITER", "LAND", "RTL", "SMART_RTL", "AUTO_RTL", "BRAKE"),
}
# Of those, the ones that end the flight on the ground by themselves (a HOLD / LOITER hovers
# until something else happens).
_LANDING: dict[str, tuple[str, ...]] = {
    "px4": ("LAND", "RTL", "PRECLAND"),
    "ardupilot": ("LAND", "RTL", "SMART_RTL", "AUTO_RTL"),
}
# Modes a pilot flies on the sticks.
_PILOT: dict[str, tuple[str, ...]] = {
    "px4": ("MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED", "RATTITUDE", "ORBIT"),
    "ardupilot": ("STABILIZE", "ACRO", "ALT_HOLD", "DRIFT", "SPORT", "POSHOLD", "FLOWHOLD", "ZIGZAG"),
}
# PX4's own spelling of its AUTO sub modes (commander's nav_state names, as QGC's logs show them)
_PX4_LONG = {"HOLD": "AUTO.LOITER", "LAND": "AUTO.LAND", "RTL": "AUTO.RTL", "PRECLAND": "AUTO.PRECLAND",
             "MISSION": "AUTO.MISSION", "TAKEOFF": "AUTO.TAKEOFF", "READY": "AUTO.READY",
             "FOLLOW_TARGET": "AUTO.FOLLOW_TARGET", "VTOL_TAKEOFF": "AUTO.VTOL_TAKEOFF"}


def _check_flavour(flavour: str) -> Flavour:
    if flavour not in FLAVOURS:
        raise ModeError(f"unknown autopilot flavour {flavour!r}: expected 'px4' or 'ardupilot'")
    return flavour  # type: ignore[return-value]


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 ``custom_mode`` of a (main, sub) mode pair."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ModeError(f"PX4 main/sub mode out of range: main={main} sub={sub}")
    return (main << 16) | (sub << 24)


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 ``custom_mode`` (the low 16 bits are reserved)."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def flavour_of_autopilot(mav_autopilot: int) -> Optional[Flavour]:
    """The flavour of a HEARTBEAT ``autopilot`` field, None for anything else."""
    if mav_autopilot == MAV_AUTOPILOT_PX4:
        return "px4"
    if mav_autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot"
    return None


def mav_autopilot_of(flavour: Flavour) -> int:
    """The HEARTBEAT ``autopilot`` value a vehicle of this flavour sends."""
    return MAV_AUTOPILOT_PX4 if _check_flavour(flavour) == "px4" else MAV_AUTOPILOT_ARDUPILOTMEGA


def mode_names(flavour: Flavour) -> tuple[str, ...]:
    """Canonical mode names of a flavour."""
    table = _PX4_MODES if _check_flavour(flavour) == "px4" else _APM_MODES
    return tuple(table)


def canonical_mode(flavour: Flavour, name: str) -> str:
    """The canonical spelling of a mode name or alias; ModeError if unknown."""
    key = name.strip().upper()
    if _check_flavour(flavour) == "px4":
        table, aliases = _PX4_MODES, _PX4_ALIASES
    else:
        table, aliases = _APM_MODES, _APM_ALIASES
    key = aliases.get(key, key)
    if key not in table:
        raise ModeError(f"unknown {flavour} mode {name!r}: expected one of {', '.join(table)}")
    return key


def mode_name(flavour: Flavour, custom_mode: int) -> str:
    """Canonical name of a HEARTBEAT ``custom_mode``; ``UNKNOWN(<value>)`` if not in the table."""
    if _check_flavour(flavour) == "px4":
        main, sub = px4_main_sub(int(custom_mode))
        name = _PX4_BY_MAIN_SUB.get((main, sub))
        if name is None and main not in (PX4_MAIN_AUTO, PX4_MAIN_POSCTL):
            # only AUTO and POSCTL have sub modes; elsewhere a stray sub byte is ignored
            name = _PX4_BY_MAIN_SUB.get((main, 0))
    else:
        name = _APM_BY_NUMBER.get(int(custom_mode))
    return name if name is not None else f"UNKNOWN({int(custom_mode)})"


def custom_mode_of(flavour: Flavour, name: str) -> int:
    """HEARTBEAT ``custom_mode`` of a mode name (canonical or alias)."""
    key = canonical_mode(flavour, name)
    if flavour == "px4":
        return px4_custom_mode(*_PX4_MODES[key])
    return _APM_MODES[key]


def do_set_mode_params(flavour: Flavour, name: str, armed: bool) -> tuple[float, float, float]:
    """(param1, param2, param3) of ``MAV_CMD_DO_SET_MODE`` (176) for a mode.

    PX4: param1 = CUSTOM_MODE_ENABLED (+ SAFETY_ARMED when armed), param2 = main, param3 = sub.
    ArduPilot: param1 = CUSTOM_MODE_ENABLED, param2 = mode number, param3 = 0.
    """
    key = canonical_mode(flavour, name)
    if flavour == "px4":
        main, sub = _PX4_MODES[key]
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        return float(base), float(main), float(sub)
    return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(_APM_MODES[key]), 0.0


def mode_from_do_set_mode(flavour: Flavour, param1: float, param2: float, param3: float) -> Optional[str]:
    """Inverse of :func:`do_set_mode_params` for a vehicle: the canonical mode name asked
    for, or None when the command does not carry a known custom mode."""
    if not int(param1) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    if _check_flavour(flavour) == "px4":
        return _PX4_BY_MAIN_SUB.get((int(param2), int(param3)))
    return _APM_BY_NUMBER.get(int(param2))


def offboard_mode(flavour: Flavour) -> str:
    """The mode in which the vehicle follows external attitude/rate setpoints."""
    return _OFFBOARD[_check_flavour(flavour)]


def hold_mode(flavour: Flavour) -> str:
    """The mode to fall back to for a hover in place."""
    return _HOLD[_check_flavour(flavour)]


def land_mode(flavour: Flavour) -> str:
    return _LAND[_check_flavour(flavour)]


def canonical_or_none(flavour: Flavour, name: Optional[str]) -> Optional[str]:
    """:func:`canonical_mode`, or None for None or a name not in the table (e.g. ``UNKNOWN(7)``)."""
    if name is None:
        return None
    try:
        return canonical_mode(flavour, name)
    except ModeError:
        return None


def safe_end_modes(flavour: Flavour) -> tuple[str, ...]:
    """The modes in which the autopilot flies the vehicle to safety on its own (see _SAFE_END)."""
    return _SAFE_END[_check_flavour(flavour)]


def is_safe_end_mode(flavour: Flavour, name: Optional[str]) -> bool:
    return canonical_or_none(flavour, name) in _SAFE_END[_check_flavour(flavour)]


def lands_by_itself(flavour: Flavour, name: Optional[str]) -> bool:
    """A safe end mode that ends on the ground (LAND, RTL ...), not a hover (HOLD, LOITER)."""
    return canonical_or_none(flavour, name) in _LANDING[_check_flavour(flavour)]


def is_pilot_mode(flavour: Flavour, name: Optional[str]) -> bool:
    return canonical_or_none(flavour, name) in _PILOT[_check_flavour(flavour)]


def long_name(flavour: Flavour, name: str) -> str:
    """How the autopilot itself names a mode: PX4's AUTO sub modes as ``AUTO.RTL``,
    ``AUTO.LAND``, ``AUTO.LOITER`` ...; everything else its canonical name."""
    key = canonical_or_none(flavour, name) or name
    return _PX4_LONG.get(key, key) if flavour == "px4" else key
